"""``python -m contingency.sweep``."""
import sys

from contingency.sweep.cli import main

sys.exit(main())
