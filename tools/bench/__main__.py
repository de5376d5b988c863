"""``python -m vilc.tools.bench``: see :func:`vilc.tools.bench.main`."""

import sys

from vilc.tools.bench import main

sys.exit(main())
