"""lvuq.lv"""
