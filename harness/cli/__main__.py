"""`python -m harness.cli`: what torchrun and the launchers start on every process."""

import sys

from harness.cli.main import main

sys.exit(main())
