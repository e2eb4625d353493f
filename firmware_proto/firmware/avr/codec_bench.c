/* codec_bench.c - AVR cycle counts of the codec, for bench/bench_firmware.py.
 *
 * Runs under the simavr harness (hil/simavr), which times each GPIOR0-marked section
 * with simavr's cycle counter: 1 = encode a STATE frame, 2 = decode a CMD frame,
 * 3 = CRC-32C of a STATE body (88 bytes).  Interrupts stay off: the counts are the
 * codec alone.
 */
#include <avr/io.h>
#include <string.h>

#include "../fp_codec.h"

static fp_msg_t msg;
static uint8_t frame[FP_MAX_ENCODED];
static uint8_t cmd_frame[FP_MAX_ENCODED];
static fp_frame_t out;
static volatile uint32_t sink;

int main(void) {
    memset(&msg, 0, sizeof msg);
    for (uint8_t i = 0; i < FP_N_ADC; i++) {
        msg.state.adc[i] = (uint16_t)(100u * i + 7u);
    }
    msg.state.t_us = 1234567890123ULL;
    msg.state.sample_seq = 246913;
    fp_msg_t cmd;
    memset(&cmd, 0, sizeof cmd);
    for (uint8_t i = 0; i < FP_N_VALVES; i++) {
        cmd.cmd.valves.mode[i] = (uint8_t)(i % 3u);
        cmd.cmd.valves.duty[i] = (uint8_t)(i * 6u);
    }
    uint8_t cmd_len = fp_encode(FP_CMD, 1, 7, &cmd, cmd_frame);
    for (;;) {
        GPIOR0 = 1;
        uint8_t n = fp_encode(FP_STATE, 1, 2, &msg, frame);
        GPIOR0 = 0;
        GPIOR0 = 2;
        fp_status_t st = fp_decode_block(cmd_frame, (size_t)(cmd_len - 1u), &out);
        GPIOR0 = 0;
        GPIOR0 = 3;
        uint32_t c = fp_crc32c(frame, 88, 0);
        GPIOR0 = 0;
        sink = c + n + (uint32_t)st;
        msg.state.sample_seq++;
    }
}
