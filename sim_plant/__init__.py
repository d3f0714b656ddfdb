"""sim_plant: the plant simulator: motor drives, the 2-DOF arm and the wearer's EMG."""

import rtexo  # noqa: F401 - installs rtexo/compiled.py's guard before any compiled module of the plant loads
