/* The board's platform on the STM32F405 (board/board.h): TIM2 (32 bits at 1 MHz) the board clock,
 * TIM5 the wake-up at a deadline, SysTick at 1 kHz the tick's cycle count, USART1 the host link
 * (PA9/PA10, 115200 8N1), USART2 the plant link (PA2/PA3, PL_PLANT_BAUD), interrupt-driven
 * receive rings, transmit rings drained by TXE interrupts, the config store in flash sector 2.
 * Registers by address (RM0090); no vendor code.
 *
 * FW_EMULATOR (the QEMU build): QEMU's RCC is a placeholder (a PLL never locks), so the clock
 * set-up is skipped and the core runs at the 168 MHz QEMU models; its USARTs ignore the baud
 * rate and transmit synchronously (TXE always set). Only the USARTs, TIM2's counter, TIM5's update
 * interrupt and SysTick are used. */
#include <string.h>

#include "board/board.h"

#define REG(addr) (*(volatile uint32_t *)(addr))

#define RCC 0x40023800u
#define RCC_CR REG(RCC + 0x00u)
#define RCC_PLLCFGR REG(RCC + 0x04u)
#define RCC_CFGR REG(RCC + 0x08u)
#define RCC_AHB1ENR REG(RCC + 0x30u)
#define RCC_APB1ENR REG(RCC + 0x40u)
#define RCC_APB2ENR REG(RCC + 0x44u)
#define FLASH_ACR REG(0x40023C00u)
#define GPIOA 0x40020000u
#define GPIOA_MODER REG(GPIOA + 0x00u)
#define GPIOA_OSPEEDR REG(GPIOA + 0x08u)
#define GPIOA_PUPDR REG(GPIOA + 0x0Cu)
#define GPIOA_AFRL REG(GPIOA + 0x20u)
#define GPIOA_AFRH REG(GPIOA + 0x24u)
#define USART1 0x40011000u
#define USART2 0x40004400u
#define USART_SR(u) REG((u) + 0x00u)
#define USART_DR(u) REG((u) + 0x04u)
#define USART_BRR(u) REG((u) + 0x08u)
#define USART_CR1(u) REG((u) + 0x0Cu)
#define SR_ORE (1u << 3)
#define SR_RXNE (1u << 5)
#define SR_TXE (1u << 7)
#define CR1_UE (1u << 13)
#define CR1_TXEIE (1u << 7)
#define CR1_RXNEIE (1u << 5)
#define CR1_TE (1u << 3)
#define CR1_RE (1u << 2)
#define TIM2 0x40000000u
#define TIM2_CR1 REG(TIM2 + 0x00u)
#define TIM2_EGR REG(TIM2 + 0x14u)
#define TIM2_CNT REG(TIM2 + 0x24u)
#define TIM2_PSC REG(TIM2 + 0x28u)
#define TIM2_ARR REG(TIM2 + 0x2Cu)
#define TIM5 0x40000C00u
#define TIM5_CR1 REG(TIM5 + 0x00u)
#define TIM5_DIER REG(TIM5 + 0x0Cu)
#define TIM5_SR REG(TIM5 + 0x10u)
#define TIM5_EGR REG(TIM5 + 0x14u)
#define TIM5_CNT REG(TIM5 + 0x24u)
#define TIM5_PSC REG(TIM5 + 0x28u)
#define TIM5_ARR REG(TIM5 + 0x2Cu)
#define TIM5_IRQ_BIT (1u << (50u - 32u)) /* in NVIC_ISER1 */
#define CR1_CEN 1u
#define CR1_OPM (1u << 3)
#define SYST_CSR REG(0xE000E010u)
#define SYST_RVR REG(0xE000E014u)
#define SYST_CVR REG(0xE000E018u)
#define SCB_ICSR REG(0xE000ED04u)
#define ICSR_PENDSTSET (1u << 26)
#define NVIC_ISER1 REG(0xE000E104u)
#define NVIC_ICER1 REG(0xE000E184u)

#define HOST_BAUD 115200u /* LINK-SER-4 */
#define SYSTICK_HZ 1000u

static uint32_t core_hz = 168000000u, apb1_hz = 42000000u, apb2_hz = 84000000u;
#ifdef FW_EMULATOR
/* TIM2 and TIM5 (APB1 timers). QEMU 7.2's TIM2..5 (stm32f2xx_timer) count at 1 GHz / (PSC + 1)
 * of its virtual clock, whatever RCC says (measured: 502.6 million counts in 0.5026 s over QMP),
 * from reset, free-running. */
static uint32_t apb1_timer_hz = 1000000000u;
#else
static uint32_t apb1_timer_hz = 84000000u; /* APB1 /4: its timers run at twice APB1 */
#endif
static uint32_t systick_reload;
static volatile uint32_t systick_ms;

/* ------------------------------------------------------------------ clocks */

void stm32_clock_init(void)
{
#ifndef FW_EMULATOR
    /* HSI 16 MHz -> PLL: M 8 (2 MHz), N 168 (336 MHz VCO), P 2 (168 MHz SYSCLK), Q 7 (48 MHz);
     * AHB /1, APB1 /4 (42 MHz), APB2 /2 (84 MHz); 5 flash wait states at 3.3 V. No crystal is
     * assumed, so one image fits every STM32F405 board. If the PLL does not lock the board stays
     * on HSI at 16 MHz, and the rates below follow. */
    FLASH_ACR = (1u << 8) | (1u << 9) | (1u << 10) | 5u; /* PRFTEN, ICEN, DCEN, LATENCY 5 */
    RCC_PLLCFGR = 8u | (168u << 6) | (0u << 16) | (0u << 22) | (7u << 24); /* PLLSRC = HSI */
    RCC_CR |= 1u << 24;                                                  /* PLLON */
    uint32_t wait = 1000000u;
    while (!(RCC_CR & (1u << 25)) && --wait) /* PLLRDY */
        ;
    if (wait) {
        RCC_CFGR = (5u << 10) | (4u << 13) | 2u; /* PPRE1 /4, PPRE2 /2, SW = PLL */
        while (((RCC_CFGR >> 2) & 3u) != 2u)
            ;
    } else {
        FLASH_ACR = (1u << 8) | (1u << 9) | (1u << 10);
        core_hz = apb1_hz = apb2_hz = apb1_timer_hz = 16000000u; /* APB1 /1: its timers at APB1 */
    }
#endif
}

/* ------------------------------------------------------------------ the clock */

/* The board clock is TIM2's 32-bit counter at 1 MHz: it wraps modulo 2^32 exactly as the u32
 * microsecond clock the firmware expects, and it counts without an interrupt, so an interrupt
 * taken late cannot lose time. (QEMU raises one SysTick interrupt for the periods a vCPU thread
 * the host descheduled missed: a clock counted from them ran 0.885 us per us with the
 * conformance suite's traffic, measured.) */
static void board_clock_start(void)
{
    RCC_APB1ENR |= 1u; /* TIM2 */
    TIM2_PSC = apb1_timer_hz / 1000000u - 1u;
    TIM2_ARR = 0xFFFFFFFFu;
    TIM2_EGR = 1u; /* UG: load the prescaler now, count from 0 */
    TIM2_CR1 = 1u; /* CEN, up-counting */
}

uint32_t plat_micros(void) { return TIM2_CNT; }

/* TIM5 (on the same clock as TIM2) wakes the loop at a deadline: one pulse, its update interrupt
 * at ARR. Before it the last millisecond before a cycle boundary was waited out awake, reading
 * TIM2 as fast as the core could: under QEMU that cost the image 21 % of a host core at rest
 * (9 % with TIM5) and, at a load of 1.4, held a host frame's bytes 2 ms apart (an idle line to
 * the board, LINK-SER-3) 10 times as often: 4-7 % of the frames sent dropped as truncated
 * against 0.1-0.8 % (measured, docs/FIRMWARE.md "Under QEMU, what it lacks"). */
static void wakeup_start(void)
{
    RCC_APB1ENR |= 1u << 3; /* TIM5 */
    TIM5_PSC = apb1_timer_hz / 1000000u - 1u;
    TIM5_EGR = 1u; /* UG: load the prescaler */
    TIM5_SR = 0;
    TIM5_DIER = 1u; /* UIE */
    NVIC_ISER1 = TIM5_IRQ_BIT;
}

static void wakeup_in(uint32_t us)
{
    TIM5_CR1 = 0;
    TIM5_CNT = 0;
    TIM5_ARR = us;
    TIM5_CR1 = CR1_CEN | CR1_OPM;
}

void TIM5_IRQHandler(void)
{
    TIM5_SR = 0;   /* UIF */
    TIM5_CR1 = 0;  /* one pulse (QEMU's model keeps counting) */
}

/* SysTick at 1 kHz counts the tick's cost in core cycles (and wakes the loop each ms): the
 * interrupt's milliseconds and the down-counter's progress within the current one, read again
 * if the interrupt's increment came between. */
void SysTick_Handler(void) { systick_ms++; }

static void systick_start(void)
{
    systick_reload = core_hz / SYSTICK_HZ - 1u;
    SYST_RVR = systick_reload;
    SYST_CVR = 0;
    SYST_CSR = 7u; /* processor clock, interrupt, enable */
}

static void systick_read(uint32_t *ms, uint32_t *elapsed)
{
    uint32_t value, pending;
    do {
        *ms = systick_ms;
        value = SYST_CVR;
        pending = SCB_ICSR & ICSR_PENDSTSET;
    } while (*ms != systick_ms);
    /* The counter reloaded and its interrupt is not taken yet (masked, or QEMU raising it late):
     * the count read is from the new period. */
    if (pending && value > systick_reload / 2u)
        (*ms)++;
    *elapsed = systick_reload - value;
}

uint32_t plat_cycles(void) /* core clock cycles: what the tick costs */
{
    uint32_t ms, elapsed;
    systick_read(&ms, &elapsed);
    return ms * (systick_reload + 1u) + elapsed;
}

/* ------------------------------------------------------------------ USARTs */

/* Ring sizes: the host link carries at most 77 B a cycle each way (docs/PROTOCOL.md 6), the
 * plant link a tick's samples in (eight obstacle fixes are 544 B) and OUTPUT, RX_FRAME and
 * COUNTERS out. */
#define HOST_RX 128u
#define HOST_TX 256u
#define PLANT_RX 256u
#define PLANT_TX 256u

typedef struct {
    uint32_t base, irq_bit, rx_size, tx_size; /* irq_bit: the USART's bit in NVIC_ISER1/ICER1 */
    volatile uint8_t *rx, *tx;
    volatile uint32_t rx_head, rx_tail, overruns; /* head written by the ISR, tail by the loop */
    volatile uint32_t tx_head, tx_tail;           /* head by the loop, tail by the ISR */
} usart_t;

static volatile uint8_t host_rx[HOST_RX], host_tx[HOST_TX], plant_rx[PLANT_RX], plant_tx[PLANT_TX];
static usart_t host, plant; /* in .bss: set by stm32_platform_start */

static void usart_start(usart_t *u, uint32_t clock_hz, uint32_t baud)
{
    USART_BRR(u->base) = (clock_hz + baud / 2u) / baud; /* oversampling 16: mantissa.fraction */
    USART_CR1(u->base) = CR1_UE | CR1_TE | CR1_RE | CR1_RXNEIE;
}

static void usart_irq(usart_t *u)
{
    uint32_t sr = USART_SR(u->base);
    if ((USART_CR1(u->base) & CR1_RXNEIE) && (sr & (SR_RXNE | SR_ORE))) {
        if (u->rx_head - u->rx_tail == u->rx_size) {
            /* Ring full: leave the byte in the data register and stop listening until the loop
             * reads. QEMU then holds the rest of the input (nothing is lost); a real UART
             * overruns, which the next read of SR counts. The NVIC line is masked too: QEMU 7.2
             * keeps the USART's interrupt raised until DR is read, whatever RXNEIE says. */
            USART_CR1(u->base) &= ~CR1_RXNEIE;
            NVIC_ICER1 = u->irq_bit;
        } else {
            uint8_t byte = (uint8_t)USART_DR(u->base); /* reading SR then DR clears ORE too */
            if (sr & SR_ORE)
                u->overruns++;
            u->rx[u->rx_head % u->rx_size] = byte;
            u->rx_head++;
        }
    }
    if ((USART_CR1(u->base) & CR1_TXEIE) && (sr & SR_TXE)) {
        if (u->tx_tail != u->tx_head) {
            USART_DR(u->base) = u->tx[u->tx_tail % u->tx_size];
            u->tx_tail++;
        } else {
            USART_CR1(u->base) &= ~CR1_TXEIE;
        }
    }
}

void USART1_IRQHandler(void) { usart_irq(&host); }
void USART2_IRQHandler(void) { usart_irq(&plant); }

static size_t usart_read(usart_t *u, uint8_t *buf, size_t max)
{
    size_t n = 0;
    while (n < max && u->rx_tail != u->rx_head) {
        buf[n++] = u->rx[u->rx_tail % u->rx_size];
        u->rx_tail++;
    }
    if (n) { /* room again: listen (a no-op unless the ring had filled) */
        __asm__ volatile("cpsid i");
        USART_CR1(u->base) |= CR1_RXNEIE;
        NVIC_ISER1 = u->irq_bit;
        __asm__ volatile("cpsie i");
    }
    return n;
}

static size_t usart_tx_free(const usart_t *u) { return u->tx_size - (u->tx_head - u->tx_tail); }

static void usart_kick(usart_t *u)
{
    /* Send while the data register is empty (on QEMU it always is: everything leaves now); what
     * is left goes out from the TXE interrupt. */
    __asm__ volatile("cpsid i");
    while (u->tx_tail != u->tx_head && (USART_SR(u->base) & SR_TXE)) {
        USART_DR(u->base) = u->tx[u->tx_tail % u->tx_size];
        u->tx_tail++;
    }
    if (u->tx_tail != u->tx_head)
        USART_CR1(u->base) |= CR1_TXEIE;
    __asm__ volatile("cpsie i");
}

static void usart_write(usart_t *u, const uint8_t *data, size_t n)
{
    for (size_t k = 0; k < n; k++) {
        u->tx[u->tx_head % u->tx_size] = data[k];
        u->tx_head++;
    }
    usart_kick(u);
}

size_t plat_host_read(uint8_t *buf, size_t max) { return usart_read(&host, buf, max); }
size_t plat_host_tx_free(void) { return usart_tx_free(&host); }
void plat_host_write(const uint8_t *data, size_t n) { usart_write(&host, data, n); }
uint32_t plat_host_overruns(void) { return host.overruns; }
size_t plat_plant_read(uint8_t *buf, size_t max) { return usart_read(&plant, buf, max); }

void plat_plant_write(const uint8_t *data, size_t n)
{
    while (n > 0) { /* plant frames are never dropped: wait for room */
        size_t room = usart_tx_free(&plant), take = room < n ? room : n;
        usart_write(&plant, data, take);
        data += take;
        n -= take;
        if (n)
            __asm__ volatile("wfi");
    }
}

void plat_wait(uint32_t timeout_us)
{
    /* Sleep until an interrupt: TIM5 at the deadline (so a cycle boundary is met to the
     * microsecond), a received byte, or SysTick's millisecond. */
    uint32_t start = plat_micros();
    if (timeout_us == 0u)
        return;
    wakeup_in(timeout_us);
    for (;;) {
        /* Interrupts masked between the test and WFI, so one that comes between cannot be slept
         * through: WFI wakes for a pending interrupt even when masked, and it is taken at cpsie. */
        __asm__ volatile("cpsid i");
        if ((uint32_t)(plat_micros() - start) >= timeout_us || host.rx_head != host.rx_tail ||
            plant.rx_head != plant.rx_tail) {
            __asm__ volatile("cpsie i");
            return;
        }
        __asm__ volatile("wfi");
        __asm__ volatile("cpsie i");
    }
}

/* ------------------------------------------------------------------ the config store */

#define STORE_MAGIC 0x41555643u /* "AUVC" */
typedef struct {
    uint32_t magic;
    fw_config_t config;
    uint16_t crc; /* CRC-16/IBM-3740 of `config`'s bytes */
} config_store_t;
extern const config_store_t _config_store;

void plat_config_load(fw_config_t *config)
{
    /* No store written (erased flash, or QEMU's zeroed flash): the built-in T200 defaults. A
     * written store must pass its CRC; one that does not is a board fault (BOARD-FLT-1). */
    const config_store_t *store = &_config_store;
    if (store->magic != STORE_MAGIC) {
        fw_config_default(config);
        return;
    }
    memset(config, 0, sizeof *config);
    if (fw_crc16((const uint8_t *)&store->config, sizeof store->config) == store->crc)
        *config = store->config;
}

/* ------------------------------------------------------------------ start */

static void usart_setup(usart_t *u, uint32_t base, uint32_t irq, volatile uint8_t *rx, uint32_t rx_size,
                        volatile uint8_t *tx, uint32_t tx_size)
{
    u->base = base;
    u->irq_bit = 1u << (irq - 32u);
    u->rx = rx;
    u->rx_size = rx_size;
    u->tx = tx;
    u->tx_size = tx_size;
}

void stm32_platform_start(void)
{
    usart_setup(&host, USART1, 37u, host_rx, HOST_RX, host_tx, HOST_TX);
    usart_setup(&plant, USART2, 38u, plant_rx, PLANT_RX, plant_tx, PLANT_TX);
    RCC_AHB1ENR |= 1u;       /* GPIOA */
    RCC_APB1ENR |= 1u << 17; /* USART2 */
    RCC_APB2ENR |= 1u << 4;  /* USART1 */
    /* PA2, PA3, PA9, PA10: alternate function 7, high speed, pull-up on the receive pins */
    GPIOA_MODER = (GPIOA_MODER & ~((3u << 4) | (3u << 6) | (3u << 18) | (3u << 20))) |
                  (2u << 4) | (2u << 6) | (2u << 18) | (2u << 20);
    GPIOA_OSPEEDR |= (3u << 4) | (3u << 6) | (3u << 18) | (3u << 20);
    GPIOA_PUPDR = (GPIOA_PUPDR & ~((3u << 6) | (3u << 20))) | (1u << 6) | (1u << 20);
    GPIOA_AFRL = (GPIOA_AFRL & ~((0xFu << 8) | (0xFu << 12))) | (7u << 8) | (7u << 12);
    GPIOA_AFRH = (GPIOA_AFRH & ~((0xFu << 4) | (0xFu << 8))) | (7u << 4) | (7u << 8);
    usart_start(&host, apb2_hz, HOST_BAUD);
    usart_start(&plant, apb1_hz, PL_PLANT_BAUD);
    NVIC_ISER1 = host.irq_bit | plant.irq_bit;
    board_clock_start();
    wakeup_start();
    systick_start();
}
