"""fourphase replay: read MCAP sessions back, re-run bit-exactly, analyse and plot."""
