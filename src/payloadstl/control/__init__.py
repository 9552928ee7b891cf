"""Controllers: UAV inner loops, and (later) the HOCBF-QP mission controller."""
