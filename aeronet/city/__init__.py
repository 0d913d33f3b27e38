"""City sources (explicit, ITU-R P.1410 generator, GeoJSON) and the city tensors."""
