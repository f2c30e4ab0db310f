"""robot: what the user deploys. Composes camera, perception, classifier and link into the
on-board loop, runs search-pattern missions, and wires the closed-loop simulation.
"""
