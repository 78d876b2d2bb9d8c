"""``python -m monopp.data.synthetic``: run the command line (``monopp.data.synthetic.cli``)."""

import sys

from monopp.data.synthetic.cli import main

if __name__ == "__main__":
    sys.exit(main())
