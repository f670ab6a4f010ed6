"""ament_python build of ocm_perception (console scripts go to lib/<package>)."""
from setuptools import find_packages, setup

package_name = 'ocm_perception'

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
    description='Scene state from raw observations.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'perception_node = ocm_perception.perception_node:main',
        ],
    },
)
