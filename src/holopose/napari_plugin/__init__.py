"""holopose in napari (``pip install holopose[napari]``): an npe2 plugin.

The manifest is ``holopose/napari.yaml``. Its contributions:

- readers (:mod:`._reader`): holograms (TIFF and stacks, NumPy ``.npy``, Koala ``.bin``,
  PNG/JPEG and the other images Pillow reads) and holopose pose files (CSV, JSON lines);
- sample data (:mod:`._sample_data`): a simulated hologram and a short simulated stream;
- widgets: the set-up (:mod:`.setup_widget`), refocus with the Z methods
  (:mod:`.refocus_widget`), the decode overlay (:mod:`.decode_widget`) and tracking
  (:mod:`.track_widget`).

Nothing here is imported by ``import holopose``; napari, Qt (through qtpy) and torch are
imported by the modules that need them, when napari calls them. :mod:`.refocus` and
:mod:`.overlay` are plain library code (no Qt) that the widgets use and the tests check.
"""
