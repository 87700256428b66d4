"""``python -m sim_vehicle`` runs the emulator (same as ``sim-vehicle``)."""

import sys

from sim_vehicle.cli import main

sys.exit(main())
