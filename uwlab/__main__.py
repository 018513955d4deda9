import sys

from uwlab.cli.main import main

sys.exit(main())
