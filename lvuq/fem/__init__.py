"""lvuq.fem"""
