"""Visualisation in Rerun: the map-to-image frame, colours, per-message logging, the viewer process, recordings."""
