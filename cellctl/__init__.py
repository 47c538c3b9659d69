"""cellctl: test-cell automation daemon for rapid dual-ramp air-charge characterisation."""

__version__ = "0.1.0"
