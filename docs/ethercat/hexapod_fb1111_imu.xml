<?xml version="1.0" encoding="UTF-8"?>
<!-- Generated from ethercat_layout.json (hexapod-ethercat v1, sha256 17a61a6148dfeb84b1a228016b9c1b6048ac20f70e63bfcc391fc2d45e9940b2); do not edit: regenerate it with the write-esi option of hexapod ecat-sim. Units and scales of the entries are in the entry names: physical value = raw * scale. -->
<EtherCATInfo Version="1.6">
  <Vendor><Id>#x00000002</Id><Name>Beckhoff Automation GmbH</Name></Vendor>
  <Descriptions>
    <Groups><Group><Type>Hexapod</Type><Name>Hexapod robot I/O</Name></Group></Groups>
    <Devices>
      <Device Physics="YY">
        <Type ProductCode="#x48580001" RevisionNo="#x00000001">FB1111 IMU</Type>
        <Name>FB1111 IMU: IMU (CHR-6d) and battery</Name>
        <GroupType>Hexapod</GroupType>
        <Fmmu>Inputs</Fmmu>
        <Sm StartAddress="#x1100" ControlByte="#x20" DefaultSize="20" Enable="1">Inputs</Sm>
        <TxPdo Fixed="1" Mandatory="1" Sm="3">
          <Index>#x1a00</Index><Name>Inputs</Name>
          <Entry><Index>#x6000</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>gyro 0 [0.001 rad/s]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>2</SubIndex><BitLen>16</BitLen><Name>gyro 1 [0.001 rad/s]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6000</Index><SubIndex>3</SubIndex><BitLen>16</BitLen><Name>gyro 2 [0.001 rad/s]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>accelerometer 0 [0.001 m/s^2]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>2</SubIndex><BitLen>16</BitLen><Name>accelerometer 1 [0.001 m/s^2]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6001</Index><SubIndex>3</SubIndex><BitLen>16</BitLen><Name>accelerometer 2 [0.001 m/s^2]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>roll_pitch 0 [0.0001 rad]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6002</Index><SubIndex>2</SubIndex><BitLen>16</BitLen><Name>roll_pitch 1 [0.0001 rad]</Name><DataType>INT</DataType></Entry>
          <Entry><Index>#x6003</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>battery_voltage [0.001 V]</Name><DataType>UINT</DataType></Entry>
          <Entry><Index>#x6004</Index><SubIndex>1</SubIndex><BitLen>16</BitLen><Name>status [1 bits]</Name><DataType>UINT</DataType></Entry>
        </TxPdo>
        <Eeprom>
          <ByteSize>384</ByteSize>
          <ConfigData>0500000000000000000000000000</ConfigData>
        </Eeprom>
      </Device>
    </Devices>
  </Descriptions>
</EtherCATInfo>
