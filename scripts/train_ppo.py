#!/usr/bin/env python
"""Thin wrapper: ``python scripts/train_ppo.py ARGS`` is ``dopcbf train ARGS``."""

import sys

from dopcbf_gym.cli import main

if __name__ == "__main__":
    sys.exit(main(["train", *sys.argv[1:]]))
