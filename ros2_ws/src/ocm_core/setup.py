"""ament_python build of ocm_core (console scripts go to lib/<package>)."""
from glob import glob

from setuptools import find_packages, setup

package_name = 'ocm_core'

setup(
    name=package_name,
    version='0.1.0',
    packages=find_packages(exclude=['test']),
    package_data={package_name: ['**/*.yaml']},
    data_files=[
        ('share/ament_index/resource_index/packages', ['resource/' + package_name]),
        ('share/' + package_name, ['package.xml']),
        ('share/' + package_name + '/tasks', glob('ocm_core/tasks/*.yaml')),
    ],
    install_requires=['setuptools'],
    zip_safe=False,
    maintainer='ocm developers',
    maintainer_email='dev@example.com',
    description=('The ROS-free, numpy-only model of the cell: constants, scene, task and its '
                 'schema, the Markov rules, the OCM and linear rewards, scripted plans, frames, '
                 'the skill-backend protocol and the abstract backend.'),
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
        ],
        'ocm.skill_backends': [
            'abstract = ocm_core.backend:AbstractBackend',
        ],
    },
)
