"""Tutorial scenes."""
