#!/usr/bin/env python3
"""Print the pins of every distribution pip installed into this interpreter.

Run with the venv's python and paste the output below the header of
requirements/requirements.txt. Distributions without pip's INSTALLER mark (the
egg-info folders that ROS wheels embed) are left out: they are not on any index.
"""
import importlib.metadata as metadata


def main() -> None:
    pins = {}
    for dist in metadata.distributions():
        if (dist.read_text('INSTALLER') or '').strip() == 'pip':
            pins[dist.metadata['Name'].lower()] = dist.version.replace('+cpu', '')
    for name in sorted(pins):
        if name != 'pip':
            print(f'{name}=={pins[name]}')


if __name__ == '__main__':
    main()
