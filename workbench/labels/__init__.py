"""Label generation from instance-segmented reconstructions (the localisation thesis, 4.1-4.2)."""
