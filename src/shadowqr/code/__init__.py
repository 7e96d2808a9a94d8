"""The QR symbol: encoding with segno, Reed-Solomon blocks, capacities."""
