"""Package metadata and dependencies, all read from `settings.ini` (nbdev 2 layout)."""
from configparser import ConfigParser
import setuptools

cfg = ConfigParser(delimiters=['='])
cfg.read('settings.ini', encoding='utf-8')
cfg = cfg['DEFAULT']
reqs = lambda key: cfg.get(key, '').split()
EXTRAS = ('train', 'lerobot', 'vlm', 'notebooks', 'sim', 'docs', 'dev')
extras = {k: reqs(f'{k}_requirements') for k in EXTRAS}

setuptools.setup(
    name=cfg['lib_name'], version=cfg['version'], description=cfg['description'],
    author=cfg['author'], author_email=cfg['author_email'], license=cfg['license'],
    keywords=cfg['keywords'].split(), url=cfg['git_url'],
    long_description=open('README.md', encoding='utf-8').read(), long_description_content_type='text/markdown',
    packages=setuptools.find_packages(include=[cfg['lib_path'], cfg['lib_path'] + '.*']),
    include_package_data=True, package_data={cfg['lib_path']: ['example/**/*']}, zip_safe=False, python_requires='>=' + cfg['min_python'],
    install_requires=reqs('requirements'),
    extras_require={**extras, 'all': sorted({r for k, v in extras.items() if k != 'dev' for r in v})},
    classifiers=[*(f'Programming Language :: Python :: 3.{v}' for v in (10, 11, 12)), 'Intended Audience :: Science/Research'],
    entry_points={'nbdev': [f"{cfg['lib_path']}={cfg['lib_path']}._modidx:d"], 'console_scripts': reqs('console_scripts')},
)
