"""ament_python build of ocm_skills (console scripts go to lib/<package>)."""
from setuptools import find_packages, setup

package_name = 'ocm_skills'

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
    description='Skills over a robot-agnostic arm interface and the skill action server.',
    license='Apache-2.0',
    entry_points={
        'console_scripts': [
            'skill_server = ocm_skills.skill_server_node:main',
        ],
        'ocm.skill_backends': [
            'physics = ocm_skills.backends:PhysicsBackend',
            'graph = ocm_skills.graph_backend:GraphBackend',
            'graph_abstract = ocm_skills.graph_backend:AbstractGraphBackend',
        ],
    },
)
