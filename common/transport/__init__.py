"""Transport: the Zenoh bus (the only module that imports zenoh) and network helpers."""
