"""Background jobs: the job manager the studio and the CLI share, and the worker process."""
