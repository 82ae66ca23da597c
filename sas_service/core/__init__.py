"""The pure SAS: the paper's blocks in pipeline order, the look-ahead, the hybrid; no Zenoh."""
