import sys

from choreo.cli.main import main

sys.exit(main())
