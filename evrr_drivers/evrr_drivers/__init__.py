"""EVRR-K Elmo/CiA 402 drive layer (sim and CANopen backends), the 1 kHz driver node, the launcher and the jump command."""
