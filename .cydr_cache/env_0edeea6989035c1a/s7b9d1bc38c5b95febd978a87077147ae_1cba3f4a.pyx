# cython: language_level=3
# cython: boundscheck=False
# cython: wraparound=False
# cython: initializedcheck=False
# cython: cdivision=True

from cpython.bytearray cimport PyByteArray_AS_STRING
from libc.stdint cimport (
    int8_t,
    int16_t,
    int32_t,
    int64_t,
    uint8_t,
    uint16_t,
    uint32_t,
    uint64_t,
)

import numpy as np

cimport cython
cimport numpy as cnp

from cydr._every_supported_cython cimport (
    DecodedStringCollection,
    ENCAPSULATION_HEADER_SIZE,
    STRING_COLLECTION_MODE_NUMPY,
    advance_boolean_field,
    advance_float32_field,
    advance_float64_field,
    advance_int16_field,
    advance_int32_field,
    advance_int64_field,
    advance_int8_field,
    advance_primitive_array_position,
    advance_primitive_sequence_position,
    advance_string_array_position,
    advance_string_field,
    advance_string_sequence_position,
    advance_uint16_field,
    advance_uint32_field,
    advance_uint64_field,
    advance_uint8_field,
    bool_sequence_ptr,
    float32_sequence_ptr,
    float64_sequence_ptr,
    int16_sequence_ptr,
    int32_sequence_ptr,
    int64_sequence_ptr,
    int8_sequence_ptr,
    read_boolean_field,
    read_float32_field,
    read_float64_field,
    read_int16_field,
    read_int32_field,
    read_int64_field,
    read_int8_field,
    read_primitive_array_object,
    read_primitive_sequence_object,
    read_string_array_object,
    read_string_field,
    read_string_sequence_object,
    read_uint16_field,
    read_uint32_field,
    read_uint64_field,
    read_uint8_field,
    require_consumed,
    require_fixed_length,
    string_collection_length,
    uint16_view_ptr,
    uint32_view_ptr,
    uint64_view_ptr,
    uint8_view_ptr,
    validate_encapsulation_header,
    write_boolean_field,
    write_encapsulation_header,
    write_float32_field,
    write_float64_field,
    write_int16_field,
    write_int32_field,
    write_int64_field,
    write_int8_field,
    write_primitive_array,
    write_primitive_sequence,
    write_string_array,
    write_string_field,
    write_string_sequence,
    write_uint16_field,
    write_uint32_field,
    write_uint64_field,
    write_uint8_field,
)


cpdef Py_ssize_t compute_serialized_size_s7b9d1bc38c5b95febd978a87077147ae(
    bytes arg_0,
    bytes arg_1,
    uint64_t arg_2,
    bytes arg_3,
    bytes arg_4,
    bint arg_5,
    bytes arg_6,
    bytes arg_7,
    object arg_8,
    uint64_t arg_9,
    bint arg_10,
    bytes arg_11,
    cnp.float64_t arg_12,
    bytes arg_13,
) except -1:
    cdef Py_ssize_t pos = 0

    pos = advance_string_field(pos, arg_0)
    pos = advance_string_field(pos, arg_1)
    pos = advance_uint64_field(pos)
    pos = advance_string_field(pos, arg_3)
    pos = advance_string_field(pos, arg_4)
    pos = advance_boolean_field(pos)
    pos = advance_string_field(pos, arg_6)
    pos = advance_string_field(pos, arg_7)
    pos = advance_string_sequence_position(pos, arg_8)
    pos = advance_uint64_field(pos)
    pos = advance_boolean_field(pos)
    pos = advance_string_field(pos, arg_11)
    pos = advance_float64_field(pos)
    pos = advance_string_field(pos, arg_13)
    return pos + ENCAPSULATION_HEADER_SIZE


cpdef bytearray serialize_s7b9d1bc38c5b95febd978a87077147ae(
    bytes arg_0,
    bytes arg_1,
    uint64_t arg_2,
    bytes arg_3,
    bytes arg_4,
    bint arg_5,
    bytes arg_6,
    bytes arg_7,
    object arg_8,
    uint64_t arg_9,
    bint arg_10,
    bytes arg_11,
    cnp.float64_t arg_12,
    bytes arg_13,
):
    cdef Py_ssize_t total_size = compute_serialized_size_s7b9d1bc38c5b95febd978a87077147ae(
        arg_0,
        arg_1,
        arg_2,
        arg_3,
        arg_4,
        arg_5,
        arg_6,
        arg_7,
        arg_8,
        arg_9,
        arg_10,
        arg_11,
        arg_12,
        arg_13,
    )
    cdef bytearray output = bytearray(total_size)
    cdef unsigned char* buffer = <unsigned char*> PyByteArray_AS_STRING(output)
    cdef unsigned char* payload = buffer + ENCAPSULATION_HEADER_SIZE
    cdef Py_ssize_t pos = 0

    write_encapsulation_header(buffer)

    pos = write_string_field(payload, pos, arg_0)
    pos = write_string_field(payload, pos, arg_1)
    pos = write_uint64_field(payload, pos, arg_2)
    pos = write_string_field(payload, pos, arg_3)
    pos = write_string_field(payload, pos, arg_4)
    pos = write_boolean_field(payload, pos, arg_5)
    pos = write_string_field(payload, pos, arg_6)
    pos = write_string_field(payload, pos, arg_7)
    pos = write_string_sequence(payload, pos, arg_8)
    pos = write_uint64_field(payload, pos, arg_9)
    pos = write_boolean_field(payload, pos, arg_10)
    pos = write_string_field(payload, pos, arg_11)
    pos = write_float64_field(payload, pos, arg_12)
    pos = write_string_field(payload, pos, arg_13)
    return output


cpdef tuple deserialize_s7b9d1bc38c5b95febd978a87077147ae(
    const unsigned char[::1] data,
    int string_collection_mode=STRING_COLLECTION_MODE_NUMPY,
):
    cdef const unsigned char[::1] payload
    cdef Py_ssize_t pos = 0
    cdef bytes arg_0
    cdef bytes arg_1
    cdef uint64_t arg_2
    cdef bytes arg_3
    cdef bytes arg_4
    cdef bint arg_5
    cdef bytes arg_6
    cdef bytes arg_7
    cdef object arg_8
    cdef uint64_t arg_9
    cdef bint arg_10
    cdef bytes arg_11
    cdef cnp.float64_t arg_12
    cdef bytes arg_13

    validate_encapsulation_header(data)
    payload = data[ENCAPSULATION_HEADER_SIZE:]

    arg_0 = read_string_field(payload, &pos)
    arg_1 = read_string_field(payload, &pos)
    arg_2 = read_uint64_field(payload, &pos)
    arg_3 = read_string_field(payload, &pos)
    arg_4 = read_string_field(payload, &pos)
    arg_5 = read_boolean_field(payload, &pos)
    arg_6 = read_string_field(payload, &pos)
    arg_7 = read_string_field(payload, &pos)
    arg_8 = read_string_sequence_object(payload, &pos).to_final(string_collection_mode)
    arg_9 = read_uint64_field(payload, &pos)
    arg_10 = read_boolean_field(payload, &pos)
    arg_11 = read_string_field(payload, &pos)
    arg_12 = read_float64_field(payload, &pos)
    arg_13 = read_string_field(payload, &pos)
    require_consumed(payload, pos)
    return (
        arg_0,
        arg_1,
        arg_2,
        arg_3,
        arg_4,
        arg_5,
        arg_6,
        arg_7,
        arg_8,
        arg_9,
        arg_10,
        arg_11,
        arg_12,
        arg_13,
    )
