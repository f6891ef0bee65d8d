"""Physics of Kim & Tilbury (2004), section 3, one module per part. All functions are numba-compiled scalars
(no arrays allocated) so that heli_sitl/model.py can sum them in the compiled hot path."""
