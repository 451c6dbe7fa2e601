# Put first on PYTHONPATH, this makes `import rerun` fail as if rerun-sdk were not installed.
raise ImportError("rerun-sdk hidden for a test")
