import sys

from twisttilt.app.cli import main

sys.exit(main())
