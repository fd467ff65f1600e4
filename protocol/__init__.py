"""Dynamixel Protocol 1.0 and MicroStrain MIP codecs (construct), the MX-64 control table.

Modules: ``dynamixel``, ``mip``, ``mx64``; exceptions in ``errors``. Imports neither
``omburo.host`` nor ``omburo.sim_hw``.
"""

from .errors import REASONS, DynamixelError, MipError, ProtocolError

__all__ = ["REASONS", "DynamixelError", "MipError", "ProtocolError"]
