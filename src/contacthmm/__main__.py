import sys

from contacthmm.cli.main import main

sys.exit(main())
