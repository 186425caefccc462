"""The GGUI viewer: a window over a live simulation or a saved run (``window``), the
sessions that feed it (``session``), drawing (``render``), the free camera (``camera``)
and colour maps (``colors``). Imported only where a window or a screenshot is wanted:
headless runs never load ``ti.ui``."""
