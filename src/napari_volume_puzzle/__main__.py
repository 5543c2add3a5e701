"""``python -m napari_volume_puzzle``: the ``volume-puzzle`` command."""

import sys

from .cli import main

if __name__ == "__main__":
    sys.exit(main())
