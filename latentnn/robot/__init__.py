"""The real-robot path: wire protocol, client, servers and pixel success detectors."""
