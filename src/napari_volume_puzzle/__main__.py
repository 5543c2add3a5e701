"""``python -m napari_volume_puzzle``: the ``volume-puzzle`` command."""

import sys

from .cli import main

sys.exit(main())
