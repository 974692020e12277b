"""lvuq.sweep"""
