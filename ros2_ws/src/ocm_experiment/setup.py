"""ament_python build of ocm_experiment (console scripts go to lib/<package>)."""
from setuptools import find_packages, setup

package_name = 'ocm_experiment'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['**/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='ocm developers',
    maintainer_email='dev@example.com',
    description=('The Table 1 experiment of Liu et al. 2020: grid, runner, metrics, statistics, '
                 'report and plots.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'ocm_experiment = ocm_experiment.cli:experiment_main',
        ],
    },
)
