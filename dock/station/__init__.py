"""The docking station's link side: the server, the store (SQLite or PostgreSQL), its schema, the `neurehab dock` commands and the read-only web view (`web/`); torch-free."""
