"""shadowqr: embed QR codes into 3D-printable meshes that read under a directional light."""
__version__ = "0.1.0"
