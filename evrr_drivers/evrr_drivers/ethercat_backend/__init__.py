"""The EtherCAT backend: a SOEM (pysoem) master for Elmo drives speaking CiA 402 over CoE, and
an emulated Elmo EtherCAT slave (raw EtherType 0x88A4 frames) for tests and users without
hardware. Nothing here is imported by evrr_drivers at import time: pysoem is needed only when
the backend is chosen."""
