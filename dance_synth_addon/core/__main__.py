"""`python -m dance_synth_addon.core ...`: see cli.py."""
import sys

from .cli import main

sys.exit(main())
