"""roompose: room localization for forklifts and AGVs carrying a SICK NAV-350."""

__version__ = "0.1.0"
