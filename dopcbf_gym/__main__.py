import sys

from dopcbf_gym.cli import main

sys.exit(main())
