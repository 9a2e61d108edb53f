"""rapins-grav: gravity-aided passive navigation with a rate azimuth platform INS (RAPINS)."""

__version__ = "0.1.0"
