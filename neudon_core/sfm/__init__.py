"""Structure from motion: a folder of photos -> a scene folder (pycolmap's SIFT, matching and mapping)."""
