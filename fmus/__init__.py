"""FMI 2.0 co-simulation slaves of cmgsim (pythonfmu): thin adapters over cmgphysics.

Each subfolder holds one FMU script with a distinct module name (pythonfmu caches
slave modules by name per process); ``base.py`` is the shared FMI layer.
"""
