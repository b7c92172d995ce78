"""CANopen motor controllers: CiA 402 drives and Roboteq controllers (driver and emulator).

``bus`` (CAN URLs, lockstep bus, ports), ``cia402`` and ``roboteq`` (codecs), ``driver``
(host side), ``emulator`` (device side), ``bridges`` (SLCAN / socketcand for other processes),
``canlog`` (candump/ASC/BLF/TRC import).
"""
