"""The docking station's link side: the server, the store (SQLite or PostgreSQL), its schema and the `neurehab dock` commands; torch-free."""
