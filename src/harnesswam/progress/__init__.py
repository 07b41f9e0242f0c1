"""The progress estimator F_phi: model, losses, data, training and milestone events."""
