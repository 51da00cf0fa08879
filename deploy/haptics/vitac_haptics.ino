// vitac_haptics.ino: the teleoperation haptics board (paper section IV-A, eq. 1).
//
// Two coin vibration motors (one per leader gripper), each switched by a logic-level
// N-MOSFET (or an NPN / ULN2003 channel) on a PWM pin, a flyback diode across each motor
// (docs/teleop-hardware.md has the wiring). The host (vitac.runtime.teleop.serial_haptics)
// sends at >= 10 Hz (30 Hz in practice), 115200 baud 8N1:
//
//   0xA5 | seq | left_intensity | left_pattern | right_intensity | right_pattern | crc8
//
// crc8 = CRC-8/SMBUS (poly 0x07, init 0x00, MSB first) of the first 6 bytes. Patterns:
// 0 off, 1 steady, 2 pulse (150 ms on / 150 off), 3 double (on 80, off 80, on 80, off 360 ms);
// an unknown pattern is off. Each valid command is answered by
//
//   0x5A | seq | flags | crc8          flags: bit0 left on, bit1 right on, bit2 timed out since last
//
// Safety: when no valid command arrived for 250 ms both motors are switched off (a crashed
// or hung host never leaves a motor running). The motors are off at power-up and reset.
// Tested in software against runtime/teleop/fake_haptics_mcu.py, which mirrors this file.

const uint8_t PIN_MOTOR[2] = {5, 6};        // PWM pins, left and right (Uno / Nano: 980 Hz PWM on 5 and 6)
const uint8_t PIN_LED = LED_BUILTIN;        // on while a motor runs
const uint8_t COMMAND_START = 0xA5, ACK_START = 0x5A, COMMAND_SIZE = 7;
const unsigned long TIMEOUT_MS = 250;

uint8_t intensity[2] = {0, 0};
uint8_t pattern[2] = {0, 0};
unsigned long lastValidMs = 0;
bool timedOut = false;
uint8_t rx[COMMAND_SIZE];
uint8_t rxLen = 0;

uint8_t crc8(const uint8_t *data, uint8_t n) {
  uint8_t crc = 0;
  for (uint8_t i = 0; i < n; i++) {
    crc ^= data[i];
    for (uint8_t b = 0; b < 8; b++) crc = (crc & 0x80) ? (uint8_t)((crc << 1) ^ 0x07) : (uint8_t)(crc << 1);
  }
  return crc;
}

bool patternOn(uint8_t p, unsigned long t) {
  if (p == 1) return true;
  if (p == 2) return (t % 300) < 150;
  if (p == 3) {
    unsigned long phase = t % 600;
    return phase < 80 || (phase >= 160 && phase < 240);
  }
  return false;
}

void motorsOff() {
  for (uint8_t m = 0; m < 2; m++) {
    intensity[m] = 0;
    pattern[m] = 0;
    analogWrite(PIN_MOTOR[m], 0);
  }
}

void acknowledge(uint8_t seq) {
  uint8_t ack[4];
  ack[0] = ACK_START;
  ack[1] = seq;
  ack[2] = (intensity[0] && pattern[0] ? 1 : 0) | (intensity[1] && pattern[1] ? 2 : 0) | (timedOut ? 4 : 0);
  ack[3] = crc8(ack, 3);
  Serial.write(ack, 4);
  timedOut = false;
}

// Take one received byte; a whole command with a good checksum is applied. On a bad checksum
// the first byte is dropped and the parser resyncs on the next 0xA5 (as the fake does).
void take(uint8_t byte) {
  if (rxLen == 0 && byte != COMMAND_START) return;
  rx[rxLen++] = byte;
  while (rxLen == COMMAND_SIZE) {
    if (crc8(rx, COMMAND_SIZE - 1) == rx[COMMAND_SIZE - 1]) {
      for (uint8_t m = 0; m < 2; m++) {
        intensity[m] = rx[2 + 2 * m];
        pattern[m] = rx[3 + 2 * m] <= 3 ? rx[3 + 2 * m] : 0;
      }
      lastValidMs = millis();
      acknowledge(rx[1]);
      rxLen = 0;
      return;
    }
    // resync: drop the first byte, keep the rest from the next start byte on
    uint8_t keep = 0;
    for (uint8_t i = 1; i < COMMAND_SIZE; i++) {
      if (keep == 0 && rx[i] != COMMAND_START) continue;
      rx[keep++] = rx[i];
    }
    rxLen = keep;
  }
}

void setup() {
  for (uint8_t m = 0; m < 2; m++) {
    pinMode(PIN_MOTOR[m], OUTPUT);
    analogWrite(PIN_MOTOR[m], 0);
  }
  pinMode(PIN_LED, OUTPUT);
  Serial.begin(115200);
}

void loop() {
  while (Serial.available() > 0) take((uint8_t)Serial.read());
  unsigned long now = millis();
  bool on = (intensity[0] && pattern[0]) || (intensity[1] && pattern[1]);
  if (on && now - lastValidMs > TIMEOUT_MS) {
    motorsOff();
    timedOut = true;
    on = false;
  }
  for (uint8_t m = 0; m < 2; m++) analogWrite(PIN_MOTOR[m], patternOn(pattern[m], now) ? intensity[m] : 0);
  digitalWrite(PIN_LED, on ? HIGH : LOW);
}
