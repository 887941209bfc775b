"""Visual odometry as a standalone library (numpy, torch, OpenCV; never imports isac_sim).

Filled in by the VO issue; the package exists now so the distribution layout is final.
"""
