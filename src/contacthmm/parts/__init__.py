"""Model parts: initial-mode, transition and emission components, each with its own M-step."""
