"""Register addresses and bit values of the MPU-9250/9255 and its AK8963.

Sources: InvenSense RM-000008 rev 1.0 (MPU-9255 register map, identical to
RM-MPU-9250A-00 rev 1.4 apart from the WHO_AM_I value) and the AKM AK8963C
datasheet MS1356-E-02. Section numbers refer to those documents.
"""

from __future__ import annotations

# --- MPU-9250/9255 accel/gyro die (RM-000008 section 3, register summary) ---
SMPLRT_DIV = 0x19  # rate = 1 kHz / (1 + div) while 0 < DLPF_CFG < 7
CONFIG = 0x1A  # b6 FIFO_MODE, b2:0 DLPF_CFG
GYRO_CONFIG = 0x1B  # b4:3 GYRO_FS_SEL, b1:0 FCHOICE_B (00 keeps the DLPF in use)
ACCEL_CONFIG = 0x1C  # b4:3 ACCEL_FS_SEL
ACCEL_CONFIG2 = 0x1D  # b3 ACCEL_FCHOICE_B, b2:0 A_DLPF_CFG
FIFO_EN = 0x23
I2C_MST_CTRL = 0x24
I2C_SLV0_ADDR = 0x25
I2C_SLV0_REG = 0x26
I2C_SLV0_CTRL = 0x27
I2C_SLV4_ADDR = 0x31
I2C_SLV4_REG = 0x32
I2C_SLV4_DO = 0x33
I2C_SLV4_CTRL = 0x34
I2C_SLV4_DI = 0x35
I2C_MST_STATUS = 0x36  # read-to-clear
INT_PIN_CFG = 0x37
INT_ENABLE = 0x38
INT_STATUS = 0x3A  # read-to-clear
ACCEL_XOUT_H = 0x3B
TEMP_OUT_H = 0x41
GYRO_XOUT_H = 0x43
EXT_SENS_DATA_00 = 0x49
I2C_MST_DELAY_CTRL = 0x67
SIGNAL_PATH_RESET = 0x68
USER_CTRL = 0x6A
PWR_MGMT_1 = 0x6B
PWR_MGMT_2 = 0x6C
FIFO_COUNTH = 0x72  # reading H latches L: always read 0x72-0x73 in one burst
FIFO_R_W = 0x74  # does not auto-increment during a burst
WHO_AM_I = 0x75

# CONFIG bits (RM-000008 4.3)
CONFIG_FIFO_MODE_STOP = 0x40  # stop writing when full instead of overwriting the oldest

# FIFO_EN bits (RM-000008 4.7): frames are written in register order
FIFO_EN_TEMP = 0x80
FIFO_EN_GYRO_XYZ = 0x70
FIFO_EN_ACCEL = 0x08
FIFO_EN_SLV0 = 0x01

# I2C_MST_CTRL (RM-000008 4.8)
I2C_MST_CTRL_WAIT_FOR_ES = 0x40  # data-ready waits for the external sensor read
I2C_MST_CLK_400KHZ = 0x0D  # 8 MHz / 20

# I2C_SLVx_ADDR / _CTRL bits (RM-000008 4.9-4.14)
I2C_SLV_READ = 0x80  # RNW bit of the slave address
I2C_SLV_EN = 0x80
I2C_SLV_LEN_MASK = 0x0F

# I2C_MST_STATUS bits (RM-000008 4.15)
I2C_MST_STATUS_SLV4_DONE = 0x40
I2C_MST_STATUS_SLV4_NACK = 0x10

# INT_STATUS bits (RM-000008 4.19)
INT_STATUS_FIFO_OFLOW = 0x10

# USER_CTRL bits (RM-000008 4.29)
USER_CTRL_FIFO_EN = 0x40
USER_CTRL_I2C_MST_EN = 0x20
USER_CTRL_FIFO_RST = 0x04  # self-clearing

# PWR_MGMT_1 bits (RM-000008 4.30)
PWR_MGMT_1_H_RESET = 0x80
PWR_MGMT_1_SLEEP = 0x40
PWR_MGMT_1_CLK_PLL = 0x01  # auto-select the gyro PLL when ready

SIGNAL_PATH_RESET_ALL = 0x07  # gyro, accel and temperature paths

# Power-on values the simulator loads (RM-000008 section 3: all zero except these)
PWR_MGMT_1_RESET_VALUE = 0x41  # SLEEP set by the OTP on the parts seen in practice
FIFO_SIZE = 512  # bytes, MPU-6500 class (kernel inv_mpu hw_info fifo_size)

# WHO_AM_I values (kernel inv_mpu_iio.h; RM-000008 4.38 for 0x73)
WHO_AM_I_MPU9250 = 0x71
WHO_AM_I_MPU9255 = 0x73
WHO_AM_I_MPU6500 = 0x70  # accel/gyro only, no AK8963 in the package
CHIP_NAMES = {
    WHO_AM_I_MPU9255: "MPU-9255",
    WHO_AM_I_MPU9250: "MPU-9250",
    WHO_AM_I_MPU6500: "MPU-6500",
}
CHIPS_WITH_MAGNETOMETER = frozenset({WHO_AM_I_MPU9255, WHO_AM_I_MPU9250})

# MPU I2C addresses: b110100X with X = AD0 (MPU-9255 DS 7.2)
MPU_ADDRESSES = (0x68, 0x69)

# --- AK8963 (AK8963C datasheet 8.3), reachable only through the MPU's I2C master here ---
AK8963_ADDRESS = 0x0C  # fixed
AK_WIA = 0x00
AK_WIA_VALUE = 0x48  # 8.3.1 "48H: fixed"
AK_ST1 = 0x02  # b0 DRDY, b1 DOR
AK_HXL = 0x03  # HXL..HZH little-endian int16
AK_ST2 = 0x09  # b3 HOFL, b4 BITM; must be read last to release the data lock
AK_CNTL1 = 0x0A
AK_CNTL2 = 0x0B
AK_ASAX = 0x10  # fuse ROM, valid only in fuse-ROM access mode

AK_ST1_DRDY = 0x01
AK_ST1_DOR = 0x02
AK_ST2_HOFL = 0x08
AK_ST2_BITM = 0x10
AK_CNTL1_POWER_DOWN = 0x00
AK_CNTL1_FUSE_ROM = 0x0F
AK_CNTL1_16BIT = 0x10
AK_MODE_CONTINUOUS_100HZ = 0x06  # continuous measurement mode 2
AK_CNTL1_CONT_100HZ_16BIT = AK_CNTL1_16BIT | AK_MODE_CONTINUOUS_100HZ  # 0x16
AK_CNTL2_SRST = 0x01
AK_READ_LENGTH = 8  # ST1, HXL..HZH, ST2 in one slave-0 read
AK_UT_PER_LSB_16BIT = 4912.0 / 32760.0  # 0.15 uT/LSB (AK8963C 6.4; MPU-9255 DS says 15, a typo)
AK_OVERFLOW_UT = 4912.0  # HOFL when |X|+|Y|+|Z| >= 4912 uT (AK8963C 6.4.3)
AK_RATE_HZ = 100.0  # continuous mode 2
