import sys

from sim_plant.cli import main

sys.exit(main())
