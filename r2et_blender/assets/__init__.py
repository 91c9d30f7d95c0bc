"""The bundled cast of characters (``assets/characters/`` at the repository root).

- :mod:`.cards`: the character cards (JSON) and the measurements they record; bpy- and anny-free.
- :mod:`.build_characters`: the builder that makes the ``.glb`` files from the cards with the
  ``anny`` body model and Blender (``pip install -e ".[assets]"``; run on demand).
"""
