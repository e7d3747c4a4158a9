"""The map loaders' one error (a leaf, so GeoJSON and map_server loading share it)."""


class MapError(ValueError):
    """A map that cannot be used; the message names the file/source and the feature at fault."""
