"""Validation of the twin against reference models (``twin.validation.greenlight``: GreenLight)."""
