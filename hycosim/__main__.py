"""``python -m hycosim`` is the ``hycosim`` command."""

import sys

from hycosim.studies.cli import main

sys.exit(main())
