"""Learned models trained across the fleet: the shared zone-response model (:mod:`.zone_response`),
its transfer to a new facility (:mod:`.transfer`) and ``canopy bench models`` (:mod:`.bench`)."""
