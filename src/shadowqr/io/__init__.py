"""Files: reading and writing meshes, writing outputs safely, preview images."""
