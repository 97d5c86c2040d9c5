"""The contract between the processes: scenario files, zenoh keys, messages, geodesy, missions.

This package has no I/O of its own beyond reading and writing the files it defines, and it imports
nothing else of the project.
"""
