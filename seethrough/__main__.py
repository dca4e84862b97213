import sys

from seethrough.cli import main

sys.exit(main())
