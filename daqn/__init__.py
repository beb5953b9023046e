"""Deep Abstract Q-Networks (DAQN) as TorchRL modular components."""
__version__ = "0.1.0"
