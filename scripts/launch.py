#!/usr/bin/env python3
"""Start a graph of ROS 2 nodes from a YAML launch description (see docs/launcher.md)."""
import sys

from sil_tools.launcher import main

if __name__ == "__main__":
    sys.exit(main())
