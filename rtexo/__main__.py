import sys

from rtexo.cli import main

sys.exit(main())
