"""Neural fields: hash-grid encoding, geometry (SDF), uncertainty, colour, scale, background, proposals."""
