/* GENERATED from a robot file by sim_hw/robot_file.py (render_wiring_header): do not
 * edit.
 * Source: omburo.toml; docs/robot-file.md. */
#ifndef OMBURO_BOARD_AVR_WIRING_GENERATED_H
#define OMBURO_BOARD_AVR_WIRING_GENERATED_H

#define AVR_TELEMETRY_USART 0
#define AVR_TELEMETRY_RX_PORT PORTE
#define AVR_TELEMETRY_RX_BIT 0 /* PE0 = RXD0 */
#define AVR_DXL_USART 1
#define AVR_DXL_RX_PORT PORTD
#define AVR_DXL_RX_BIT 2 /* PD2 = RXD1 */
#define AVR_IMU_USART 2
#define AVR_IMU_RX_PORT PORTH
#define AVR_IMU_RX_BIT 0 /* PH0 = RXD2 */
#define AVR_DXL_DIR_DDR DDRA
#define AVR_DXL_DIR_PORT PORTA
#define AVR_DXL_DIR_BIT 0 /* PA0 */
#define AVR_DXL_BAUD 1000000UL
#define AVR_IMU_BAUD 115200UL

#endif
