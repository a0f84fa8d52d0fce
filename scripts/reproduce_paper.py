#!/usr/bin/env python
"""Reproduce the paper (same as ``dopcbf reproduce``; pass the same options)."""

import sys

from dopcbf_gym.cli import main

if __name__ == "__main__":
    sys.exit(main(["reproduce", *sys.argv[1:]]))
