"""``srvt-convert``: format conversions.

    srvt-convert mcap --from rosbag|robomimic ...   ROS bags / robomimic hdf5 -> MCAP episodes
    srvt-convert lerobot EPISODES_DIR ...           MCAP episodes -> LeRobot v3 dataset
"""

from __future__ import annotations

import sys

USAGE = __doc__.strip()


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if not argv or argv[0] in ("-h", "--help"):
        print(USAGE)
        return 0 if argv else 2
    command, rest = argv[0], argv[1:]
    if command == "lerobot":
        from converters.lerobot import lerobot_main

        return lerobot_main(rest)
    if command == "mcap":
        from converters.mcap_import_cli import mcap_main

        return mcap_main(rest)
    print(f"srvt-convert: unknown command {command!r}\n{USAGE}", file=sys.stderr)
    return 2


if __name__ == "__main__":
    sys.exit(main())
