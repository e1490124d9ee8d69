"""The Zenoh bus: config, key expressions, message models and the binary sample-frame codec."""
