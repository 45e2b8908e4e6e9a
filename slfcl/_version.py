"""The package version, in a module of its own so that any module can name it without importing
the package ``__init__`` (and with it every codec)."""
__version__ = "0.1.0"
