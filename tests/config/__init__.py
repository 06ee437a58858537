"""The configuration file and the reader of its tables."""
