"""``python -m contracts PAGE.md``: rewrite the page's marked contract tables."""

import sys

from contracts.markdown import update

if __name__ == "__main__":
    for page in sys.argv[1:] or ["docs/contracts.md"]:
        print(f"{page}: {'updated' if update(page) else 'unchanged'}")
