"""The phone: its camera (blur, exposure, noise) and the decoders that read its photo; used
by the optimizer's simulator and by the independent verifier alike, so it sits below both."""
