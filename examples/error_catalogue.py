"""Write ``docs/errors.md``: every catalogued bad input with the exact message bondsynth prints.

The data is ``tests/error_catalogue.py`` (``CASES``); ``tests/test_error_catalogue.py``
checks that each message is the one bondsynth prints and that ``docs/errors.md``
is what this script writes.

Run: ``python examples/error_catalogue.py [PATH]`` (default ``docs/errors.md``).
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent


def load_catalogue():
    """The module ``tests/error_catalogue.py``."""
    spec = importlib.util.spec_from_file_location("error_catalogue",
                                                  ROOT / "tests" / "error_catalogue.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules.setdefault(spec.name, module)  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return sys.modules[spec.name]


def main(argv: list[str] | None = None) -> int:
    """Write the page (to ``argv[0]``, default ``docs/errors.md``); return 0."""
    argv = sys.argv[1:] if argv is None else argv
    target = Path(argv[0]) if argv else ROOT / "docs" / "errors.md"
    catalogue = load_catalogue()
    target.write_text(catalogue.render_markdown() + "\n", encoding="utf-8")
    print(f"wrote {target} ({len(catalogue.CASES)} cases)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
