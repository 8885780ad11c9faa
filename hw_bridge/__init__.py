"""CAN: CiA 402 master for the real amplifiers, MuJoCo stand-in drives, bus topology."""
