import sys

from sneroadseg.cli import main

sys.exit(main())
