"""The base layer: names, configuration I/O and file I/O that every other layer may import."""
