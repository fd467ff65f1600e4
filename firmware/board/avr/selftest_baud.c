/* selftest_echo with the DXL port at 57600 and the IMU port at 57600 (U2X, UBRR = 34). */
#define SELFTEST_DXL_BAUD 57600UL
#define SELFTEST_IMU_BAUD 57600UL
#include "selftest_echo.c"
