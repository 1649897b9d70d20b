"""``python -m decap_diff.robots.import FILE --name NAME --kp KP --kd KD``: a URDF or MJCF robot as a figure spec.

``import`` is a Python keyword, so this module can be run but not imported; the code, and what it does, is in
:mod:`decap_diff.robots.importer`.
"""

from decap_diff.robots.importer import main

if __name__ == "__main__":
    raise SystemExit(main())
