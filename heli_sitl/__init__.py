"""heli_sitl: the Kim & Tilbury (2004) flybar helicopter model as a MAVLink software-in-the-loop simulator.

Importing the package changes nothing in the process: the numba cache rule lives in heli_sitl/jit.py (applied
when a compiled module is first imported), the shipped data files are found by heli_sitl/resources.py.
"""
