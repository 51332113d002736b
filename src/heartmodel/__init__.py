"""heartmodel: cardiac images to simulation-ready left-ventricle models."""

__version__ = "0.1.0"
