"""lvuq.fibers"""
