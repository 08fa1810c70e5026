"""The surface stage: read and write surfaces, check and repair them, find the openings, cap them flat, Loop subdivision."""
