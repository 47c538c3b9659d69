"""Air-path control and engine protection for one sweep (method.md 4.4, thesis Sec. 6.5, 7.3).

Modules: ``pid`` (the PID with anti-windup), ``feedforward`` (open-loop law and 2-D
feed-forward maps), ``airpath`` (open- and closed-loop controllers), ``tuning``
(automatic gain tuning on the simulator), ``limits`` (the limit monitor), ``stability``
(when the operating point is stable), ``tracking`` (how well a sweep followed its target).
"""
