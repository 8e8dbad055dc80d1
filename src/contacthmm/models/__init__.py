"""Models composed of parts: the four seed-000 switching models, their design and files."""
