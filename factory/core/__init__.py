"""What every stage shares: specs and record formats, storage, errors, hashing and seeding, locks, progress, the
Ray connection, numerics pins, provenance. Imports nothing of the stage packages above it."""
