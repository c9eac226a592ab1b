"""The dock station: the link server, its store and the store's engines, and the link commands."""
