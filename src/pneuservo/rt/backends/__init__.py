"""The I/O backends, one module each, imported only when used (:func:`pneuservo.rt.io.backend_class`).

``sim`` (:mod:`.sim`), ``plant`` (:mod:`.plant`), ``fmu`` (:mod:`.fmu`), ``udp`` (:mod:`.udp`),
``nidaqmx`` (:mod:`.ni`), ``comedi`` (:mod:`.comedi_card`), ``labjack`` (:mod:`.ljm`).
"""
