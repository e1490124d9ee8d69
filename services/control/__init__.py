"""The control service: tracking experiments on a stage, with controllers built from models."""
