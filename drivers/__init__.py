"""Drivers for the rig's DAQ hardware behind ufmd.hal: a serial board and a CAN node.

The wire protocols they speak are in ufmd.protocol, shared with the emulated devices of
hal_sim. Here: counter unwrapping (`unwrap`), the driver logic shared by both links (`daq`),
the errors only drivers raise (`errors`), and the two drivers (`serial_daq`, `can_daq`).
"""
