"""lvuq.uq"""
