"""The matplotlib backend of the command-line tools: they draw to files only, so an invalid ``MPLBACKEND``
(which makes ``import matplotlib`` itself raise) falls back to Agg with one line on stderr instead of a
traceback after the work is done."""
from __future__ import annotations

import os
import sys

__all__ = ["check_backend"]


def check_backend() -> str | None:
    """Validate ``$MPLBACKEND`` before anything imports matplotlib; an invalid value is replaced by ``Agg``
    (one warning line). Returns the rejected value, or None."""
    name = os.environ.get("MPLBACKEND")
    if not name or "matplotlib" in sys.modules:
        return None
    del os.environ["MPLBACKEND"]
    try:
        from matplotlib import rcsetup

        rcsetup.validate_backend(name)
    except ValueError:
        os.environ["MPLBACKEND"] = "Agg"
        print(f"warning: MPLBACKEND={name!r} is not a matplotlib backend; drawing with Agg (figures are files)",
              file=sys.stderr)
        return name
    os.environ["MPLBACKEND"] = name
    return None
