"""The workstation's exceptions, under one root."""

from __future__ import annotations


class WorkstationError(Exception):
    """Root of every error raised by `workstation` for a user to read: a refused command, link or setting."""
