"""State estimation as a standalone library (numpy, scipy, filterpy; never imports isac_sim or vo).

Filled in by the fusion issue; the package exists now so the distribution layout is final.
"""
