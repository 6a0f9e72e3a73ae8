"""XCP 1.x protocol-layer codes (ASAM MCD-1 XCP, part 2): command codes, packet identifiers, error codes
and the bits of the responses this slave sends."""

from __future__ import annotations

from enum import IntEnum

PID_RES, PID_ERR, PID_EV, PID_SERV = 0xFF, 0xFE, 0xFD, 0xFC
PROTOCOL_LAYER_VERSION = 0x01  # the major version byte of CONNECT's answer
TRANSPORT_LAYER_VERSION = 0x01
PROTOCOL_LAYER_VERSION_WORD = 0x0104  # as IF_DATA XCP's PROTOCOL_LAYER writes it (1.4)


class Cmd(IntEnum):
    CONNECT = 0xFF
    DISCONNECT = 0xFE
    GET_STATUS = 0xFD
    SYNCH = 0xFC
    GET_COMM_MODE_INFO = 0xFB
    GET_ID = 0xFA
    SET_MTA = 0xF6
    UPLOAD = 0xF5
    SHORT_UPLOAD = 0xF4
    BUILD_CHECKSUM = 0xF3
    DOWNLOAD = 0xF0
    DOWNLOAD_MAX = 0xEE
    SHORT_DOWNLOAD = 0xED
    SET_CAL_PAGE = 0xEB
    GET_CAL_PAGE = 0xEA
    GET_PAG_PROCESSOR_INFO = 0xE9
    COPY_CAL_PAGE = 0xE4
    CLEAR_DAQ_LIST = 0xE3
    SET_DAQ_PTR = 0xE2
    WRITE_DAQ = 0xE1
    SET_DAQ_LIST_MODE = 0xE0
    GET_DAQ_LIST_MODE = 0xDF
    START_STOP_DAQ_LIST = 0xDE
    START_STOP_SYNCH = 0xDD
    GET_DAQ_CLOCK = 0xDC
    GET_DAQ_PROCESSOR_INFO = 0xDA
    GET_DAQ_RESOLUTION_INFO = 0xD9
    GET_DAQ_EVENT_INFO = 0xD7
    FREE_DAQ = 0xD6
    ALLOC_DAQ = 0xD5
    ALLOC_ODT = 0xD4
    ALLOC_ODT_ENTRY = 0xD3


class Err(IntEnum):
    CMD_SYNCH = 0x00
    CMD_BUSY = 0x10
    DAQ_ACTIVE = 0x11
    CMD_UNKNOWN = 0x20
    CMD_SYNTAX = 0x21
    OUT_OF_RANGE = 0x22
    WRITE_PROTECTED = 0x23
    ACCESS_DENIED = 0x24
    ACCESS_LOCKED = 0x25
    PAGE_NOT_VALID = 0x26
    MODE_NOT_VALID = 0x27
    SEGMENT_NOT_VALID = 0x28
    SEQUENCE = 0x29
    DAQ_CONFIG = 0x2A
    MEMORY_OVERFLOW = 0x30
    GENERIC = 0x31
    RESOURCE_TEMPORARY_NOT_ACCESSIBLE = 0x33


class XcpError(Exception):
    """A command refused with an error packet [0xFE, code]; the message is for the log."""

    def __init__(self, code: Err, message: str = "") -> None:
        super().__init__(f"{code.name}: {message}" if message else code.name)
        self.code = code


# CONNECT: RESOURCE and COMM_MODE_BASIC
RESOURCE_CAL_PAG, RESOURCE_DAQ = 0x01, 0x04
COMM_MODE_OPTIONAL = 0x80  # GET_COMM_MODE_INFO answers; byte order Intel, byte granularity, no block mode
# GET_STATUS: SESSION_STATUS
STATUS_DAQ_RUNNING = 0x40
# GET_ID identification types
ID_ASCII, ID_A2L_NAME, ID_A2L_PATH, ID_A2L_URL, ID_A2L_FILE = 0, 1, 2, 3, 4
# SET_CAL_PAGE / GET_CAL_PAGE modes
PAGE_ECU, PAGE_XCP, PAGE_ALL = 0x01, 0x02, 0x80
PAGE_WORKING, PAGE_REFERENCE = 0, 1
# BUILD_CHECKSUM type
CHECKSUM_CRC_32 = 0x09
# DAQ: properties, key byte, timestamp mode, event properties, list modes
DAQ_PROPERTIES = 0x01 | 0x02 | 0x10  # dynamic, prescaler, timestamps
DAQ_KEY_BYTE = 0x00  # default optimisation, address extension free per entry, absolute ODT number
TIMESTAMP_SIZE_DWORD, TIMESTAMP_FIXED, TIMESTAMP_UNIT_1US = 0x04, 0x08, 0x03
EVENT_DAQ = 0x04
DAQ_MODE_TIMESTAMP, DAQ_MODE_DIRECTION_STIM, DAQ_MODE_PID_OFF = 0x10, 0x02, 0x20
DAQ_LIST_SELECTED, DAQ_LIST_RUNNING = 0x01, 0x40
TIME_UNIT_1MS = 6
