"""ament_python build of ocm_bringup (console scripts go to lib/<package>)."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'ocm_bringup'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['**/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/config', glob('config/*')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='ocm developers',
    maintainer_email='dev@example.com',
    description='Launch-free graph runner, client helpers and the ocm command line.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ocm = ocm_bringup.cli:console_main',
        ],
    },
)
