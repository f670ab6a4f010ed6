"""ament_python build of ocm_sim (console scripts go to lib/<package>)."""
from setuptools import find_packages, setup

package_name = 'ocm_sim'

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
    description='PyBullet UR5 cell and the simulator node.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'sim_node = ocm_sim.sim_node:main',
        ],
    },
)
