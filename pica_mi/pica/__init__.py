"""PiCA, Pixel Codec Avatars (Ma et al. 2021): encoder, decoders, pixel decoder, smoothness,
the trainable method, its run folders and its registry entry (``spec.py``)."""
