import sys

from stewart_rt.cli import main

sys.exit(main())
