"""lvuq.mechanics"""
