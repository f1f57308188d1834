"""L1 anomaly detection across the fleet: autoencoders, the four category detectors, scoring any CSV."""
