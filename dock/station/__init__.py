"""The docking station's services: the link server, its store and the dock's web view (``web/``)."""
