"""Using a fitted switching model: trajectory prediction and mass estimation."""
