"""Khepera II robots: serial protocol, driver, fleet, wheel units and a pseudo-terminal emulator.

Imports nothing else of the project. SI units in and out; Khepera units only in the protocol layer.
"""
