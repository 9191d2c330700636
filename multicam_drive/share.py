"""Where the package's shipped files are (weights, config, launch): one lookup for every user.

Two layouts:

- an install (``colcon build``, ``pip install`` without ``-e``): ``<prefix>/share/multicam_drive/
  {weights,config,launch}``, found through the ament index (``AMENT_PREFIX_PATH``, as
  ``ros2 run`` and ``ros2 launch`` find the package), else in the prefix this module was
  installed into (a venv without a sourced ROS environment);
- a source checkout (``pip install -e .``, ``make venv``): the checkout's own ``models/weights``,
  ``config`` and ``launch``. The code that runs reads the files next to it, so weights a
  developer exports are the ones the nodes load, even with an installed copy of the package on
  ``AMENT_PREFIX_PATH``.

Plain Python (no ROS import at module level): the models, the graph and the launch file call it.
"""
from __future__ import annotations

import sys
from pathlib import Path

PACKAGE = 'multicam_drive'
# folder under share/multicam_drive -> the same folder in a source checkout
SOURCE_LAYOUT = {'weights': 'models/weights', 'config': 'config', 'launch': 'launch',
                 'foxglove': 'docs/foxglove', 'review': 'multicam_drive/review'}


def source_root() -> Path | None:
    """The checkout this module runs from, or None for an installed copy."""
    root = Path(__file__).resolve().parents[1]
    if (root / 'package.xml').is_file() and (root / 'setup.py').is_file() \
            and (root / 'models' / '__init__.py').is_file():
        return root
    return None


def installed_share() -> Path:
    """``<prefix>/share/multicam_drive`` of an installed copy: the ament index's answer, else
    the prefix of this module (``<prefix>/lib/pythonX.Y/site-packages/multicam_drive``)."""
    try:
        from ament_index_python.packages import get_package_share_directory

        return Path(get_package_share_directory(PACKAGE))
    except (ImportError, LookupError, OSError, ValueError):
        # not importable, AMENT_PREFIX_PATH unset (OSError) or without the package (LookupError)
        return Path(__file__).resolve().parents[4] / 'share' / PACKAGE


def share_dir(kind: str) -> Path:
    """The folder of shipped ``kind`` files: ``weights``, ``config``, ``launch``,
    ``foxglove`` (the live view's layout) or ``review`` (the review page)."""
    if kind not in SOURCE_LAYOUT:
        raise ValueError(f'unknown share folder {kind!r}; one of {", ".join(SOURCE_LAYOUT)}')
    root = source_root()
    if root is not None:
        return root / SOURCE_LAYOUT[kind]
    return installed_share() / kind


def node_scripts_dir() -> Path:
    """Where the nodes' console scripts are: ``<prefix>/lib/multicam_drive`` of an ament
    install (where ``ros2 run`` looks, setup.cfg's install_scripts), else the interpreter's
    folder (a venv's ``bin/``)."""
    if source_root() is None:
        lib = installed_share().parents[1] / 'lib' / PACKAGE
        if lib.is_dir():
            return lib
    return Path(sys.executable).parent
