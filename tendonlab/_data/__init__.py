"""Data shipped in the wheel: the repository's presets/ and assets/ become
tendonlab._data.presets and tendonlab._data.assets (siblings, so a preset's
relative URDF path "../assets/x.urdf" resolves the same way as in a clone)."""
