"""The application layer: jobs that join hearts, conduction, forward model and inference engine."""
