"""The bad-input corpus imports helpers of the contingency and reach test folders (``test_sweep``'s
fake episode function, ``systems``) and its own (``bad_input_util``)."""
import sys
from pathlib import Path

_TESTS = Path(__file__).resolve().parents[1]
for _d in (_TESTS / "bad_input", _TESTS / "contingency", _TESTS / "reach"):
    if str(_d) not in sys.path:
        sys.path.insert(0, str(_d))
