#!/usr/bin/env python
"""Build the tutorial as a book: every chapter executed at its default parameters, as web pages.

    python notebooks/build_book.py           # all chapters -> notebooks/build/book/index.html
    python notebooks/build_book.py 00 05     # only those chapters
    python notebooks/build_book.py --out DIR

Pictures are embedded in the pages; equations are typeset by MathJax when a page is opened.
See metareg.notebooks.build_book.
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository's metareg, uninstalled too

from metareg.notebooks import book_main  # noqa: E402

if __name__ == "__main__":
    sys.exit(book_main())
