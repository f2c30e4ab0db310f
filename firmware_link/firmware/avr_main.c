/* ATmega328P (Arduino Uno/Nano) platform layer for the stereotrav base firmware.
 *
 * UART0 at 115200 8N1 (U2X) with interrupt-driven RX/TX rings; Timer1 gives a 1 ms tick;
 * Timer0 fast PWM drives the motors: left PWM OC0A (PD6, Arduino D6) + direction PD7 (D7),
 * right PWM OC0B (PD5, D5) + direction PB0 (D8). Quadrature encoders: left A on INT0 (PD2,
 * D2) with B on PD4 (D4), right A on INT1 (PD3, D3) with B on PB1 (D9); every edge of A is
 * ENC_UM_PER_EDGE of wheel travel, forward when A != B after the edge. The watchdog resets a hung
 * loop (the base then reboots into FAILSAFE). The boot id is a hashed EEPROM boot counter.
 */
#include <avr/eeprom.h>
#include <avr/interrupt.h>
#include <avr/io.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <util/atomic.h>

#include "base.h"

#define BAUD_UBRR 16 /* 16 MHz, U2X: 117647 baud (2.1 % from 115200, within tolerance) */
#define MOTOR_FULL_MM_S 1500
#define ENC_UM_PER_EDGE 500

static volatile uint32_t g_ms;
static volatile int16_t enc_left, enc_right;
static volatile uint8_t rx_buf[128];
static volatile uint8_t rx_head, rx_tail, rx_over;
static volatile uint8_t tx_buf[256];
static volatile uint8_t tx_head, tx_tail;
static base_t g_base;
static uint8_t g_mcusr __attribute__((section(".noinit")));

/* Read and clear the reset cause before anything else; keep the watchdog from looping. */
void early_init(void) __attribute__((naked, used, section(".init3")));
void early_init(void) {
    g_mcusr = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

ISR(TIMER1_COMPA_vect) { g_ms++; }

ISR(INT0_vect) {
    uint8_t a = (PIND >> PD2) & 1, b = (PIND >> PD4) & 1;
    if (a != b) enc_left++; else enc_left--;
}

ISR(INT1_vect) {
    uint8_t a = (PIND >> PD3) & 1, b = (PINB >> PB1) & 1;
    if (a != b) enc_right++; else enc_right--;
}

uint8_t base_read_encoders(int32_t *left_um, int32_t *right_um) {
    int16_t l, r;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        l = enc_left; r = enc_right;
        enc_left = enc_right = 0;
    }
    *left_um = (int32_t)l * ENC_UM_PER_EDGE;
    *right_um = (int32_t)r * ENC_UM_PER_EDGE;
    return 1;
}

ISR(USART_RX_vect) {
    uint8_t b = UDR0;
    uint8_t next = (uint8_t)((rx_head + 1) & 127);
    if (next == rx_tail) { rx_over = 1; return; }
    rx_buf[rx_head] = b;
    rx_head = next;
}

ISR(USART_UDRE_vect) {
    if (tx_head == tx_tail) { UCSR0B &= (uint8_t)~_BV(UDRIE0); return; }
    UDR0 = tx_buf[tx_tail];
    tx_tail++;
}

void base_tx(const uint8_t *data, size_t n) {
    for (size_t i = 0; i < n; i++) {
        uint8_t next = (uint8_t)(tx_head + 1);
        while (next == tx_tail) { /* wait for the UDRE interrupt to drain */ }
        tx_buf[tx_head] = data[i];
        tx_head = next;
        UCSR0B |= _BV(UDRIE0);
    }
}

static uint8_t duty(int32_t mm_s, uint8_t *reverse) {
    *reverse = mm_s < 0;
    if (mm_s < 0) mm_s = -mm_s;
    if (mm_s > MOTOR_FULL_MM_S) mm_s = MOTOR_FULL_MM_S;
    return (uint8_t)(mm_s * 255 / MOTOR_FULL_MM_S);
}

void base_motors(int16_t v, int16_t w) {
    int32_t half = (int32_t)w * g_base.params[7] / 2000; /* mrad/s * mm / 1000 / 2 */
    uint8_t rl, rr;
    uint8_t dl = duty((int32_t)v - half, &rl), dr = duty((int32_t)v + half, &rr);
    OCR0A = dl;
    OCR0B = dr;
    if (rl) PORTD |= _BV(PD7); else PORTD &= (uint8_t)~_BV(PD7);
    if (rr) PORTB |= _BV(PB0); else PORTB &= (uint8_t)~_BV(PB0);
}

static uint32_t millis(void) {
    uint32_t m;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { m = g_ms; }
    return m;
}

static uint32_t next_boot_id(void) {
    uint32_t count = eeprom_read_dword((uint32_t *)0) + 1;
    eeprom_update_dword((uint32_t *)0, count);
    uint32_t h = count * 2654435761UL; /* Knuth multiplicative hash: spreads a counter */
    return h ^ (h >> 16);
}

int main(void) {
    /* motors off first */
    DDRD |= _BV(PD5) | _BV(PD6) | _BV(PD7);
    DDRB |= _BV(PB0);
    TCCR0A = _BV(COM0A1) | _BV(COM0B1) | _BV(WGM01) | _BV(WGM00);
    TCCR0B = _BV(CS01); /* /8: 7.8 kHz PWM */
    OCR0A = OCR0B = 0;
    /* encoders: plain inputs (push-pull encoder outputs or external pull-ups; simavr also
     * treats a pull-up write as the pin being driven), INT0/INT1 on any edge */
    DDRD &= (uint8_t)~(_BV(PD2) | _BV(PD3) | _BV(PD4));
    DDRB &= (uint8_t)~_BV(PB1);
    EICRA = _BV(ISC00) | _BV(ISC10);
    EIFR = _BV(INTF0) | _BV(INTF1);
    EIMSK = _BV(INT0) | _BV(INT1);
    /* 1 ms tick */
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS11) | _BV(CS10); /* CTC, /64 */
    OCR1A = 249;
    TIMSK1 = _BV(OCIE1A);
    /* UART */
    UCSR0A = _BV(U2X0); /* before UBRR: simavr computes the baud rate when UBRR is written */
    UBRR0H = 0;
    UBRR0L = BAUD_UBRR;
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    wdt_enable(WDTO_120MS);
    sei();

    uint8_t cause = g_mcusr & 0x0F;
    base_init(&g_base, next_boot_id(), cause, millis());
    uint32_t last = millis();
    for (;;) {
        wdt_reset();
        while (rx_tail != rx_head) {
            uint8_t b = rx_buf[rx_tail];
            rx_tail = (uint8_t)((rx_tail + 1) & 127);
            base_rx_byte(&g_base, b, millis());
        }
        if (rx_over) { rx_over = 0; base_note_rx_overflow(&g_base); }
        uint32_t now = millis();
        if (now != last) {
            last = now;
            base_tick(&g_base, now);
        }
        /* sleep until the next interrupt (tick or byte), unless one arrived meanwhile */
        cli();
        if (rx_tail == rx_head && millis() == last) {
            sleep_enable();
            sei();
            sleep_cpu();
            sleep_disable();
        }
        sei();
    }
}
