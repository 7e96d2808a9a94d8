"""The model's surface: the prepared model, the spot and its frame, the sampled patch, the light
it needs and the wall behind it."""
