"""Built-in synthetic scenes with ground truth (the demo object, the room): analytic geometry (`geometry`),
a small ray tracer with optional sensor realism (`render`), and the scene writer (`scenes.generate_scene`).
Above `scene` (it writes scene folders), below training, meshing and evaluation (which score against it)."""
