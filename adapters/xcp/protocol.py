"""XCP protocol constants (ASAM MCD-1 XCP V1.x): command codes, response PIDs, error codes.

Only what the simulated ECU implements and the master uses; the byte layouts of each
command and response are written out where they are built (:mod:`adapters.xcp.slave`).
"""

from __future__ import annotations

# packet identifiers, slave -> master
PID_RES, PID_ERR, PID_EV, PID_SERV = 0xFF, 0xFE, 0xFD, 0xFC
MAX_DAQ_PID = 0xFB  # DTO identifiers 0x00..0xFB

# standard commands
CONNECT, DISCONNECT, GET_STATUS, SYNCH = 0xFF, 0xFE, 0xFD, 0xFC
GET_COMM_MODE_INFO, GET_ID, SET_REQUEST, GET_SEED, UNLOCK = 0xFB, 0xFA, 0xF9, 0xF8, 0xF7
SET_MTA, UPLOAD, SHORT_UPLOAD, BUILD_CHECKSUM = 0xF6, 0xF5, 0xF4, 0xF3
TRANSPORT_LAYER_CMD, USER_CMD = 0xF2, 0xF1
LEVEL_1_COMMAND, GET_VERSION = 0xC0, 0x00  # GET_VERSION is sub-command 0x00 of 0xC0
# calibration
DOWNLOAD, DOWNLOAD_NEXT, DOWNLOAD_MAX, SHORT_DOWNLOAD, MODIFY_BITS = 0xF0, 0xEF, 0xEE, 0xED, 0xEC
# data acquisition
CLEAR_DAQ_LIST, SET_DAQ_PTR, WRITE_DAQ, SET_DAQ_LIST_MODE, GET_DAQ_LIST_MODE = 0xE3, 0xE2, 0xE1, 0xE0, 0xDF
START_STOP_DAQ_LIST, START_STOP_SYNCH, GET_DAQ_CLOCK, READ_DAQ = 0xDE, 0xDD, 0xDC, 0xDB
GET_DAQ_PROCESSOR_INFO, GET_DAQ_RESOLUTION_INFO, GET_DAQ_LIST_INFO, GET_DAQ_EVENT_INFO = 0xDA, 0xD9, 0xD8, 0xD7
FREE_DAQ, ALLOC_DAQ, ALLOC_ODT, ALLOC_ODT_ENTRY = 0xD6, 0xD5, 0xD4, 0xD3

# error codes
ERR_CMD_SYNCH = 0x00
ERR_CMD_BUSY = 0x10
ERR_DAQ_ACTIVE = 0x11
ERR_CMD_UNKNOWN = 0x20
ERR_CMD_SYNTAX = 0x21
ERR_OUT_OF_RANGE = 0x22
ERR_WRITE_PROTECTED = 0x23
ERR_ACCESS_DENIED = 0x24
ERR_ACCESS_LOCKED = 0x25
ERR_SEQUENCE = 0x29
ERR_DAQ_CONFIG = 0x2A
ERR_MEMORY_OVERFLOW = 0x30
ERR_GENERIC = 0x31

# resource bits (CONNECT, GET_STATUS, GET_SEED, UNLOCK)
RES_CAL_PAG, RES_DAQ, RES_STIM, RES_PGM, RES_DBG = 0x01, 0x04, 0x08, 0x10, 0x20

# GET_ID types
ID_ASCII, ID_A2L_NAME, ID_A2L_PATH, ID_A2L_URL, ID_A2L_UPLOAD = 0, 1, 2, 3, 4

# event channel time units (GET_DAQ_EVENT_INFO): 10^(unit - 9) s
TIME_UNIT_1MS = 6

PROTOCOL_VERSION = (1, 4)   # major, minor of the protocol layer answered by GET_VERSION
TRANSPORT_VERSION = (1, 4)  # of the transport layer
