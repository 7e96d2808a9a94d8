"""The optimiser's own light simulation (§4.2) and its readability judgement."""
