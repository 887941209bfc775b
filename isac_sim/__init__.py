"""isac-sim: integrated sensing and communication (ISAC) localization co-simulation.

Heavy dependencies (Sionna RT, Mitsuba, torch) are imported lazily inside the modules that need
them, so that importing the package, loading scenarios and ``isac-sim validate`` stay fast.
"""

__version__ = "0.1.0"
