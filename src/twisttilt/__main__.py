import sys

from twisttilt.cli import main

sys.exit(main())
